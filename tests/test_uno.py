"""UNOFusion: composition of experts, uncertainty, deviation ratios and fusion (uno_gym.uno)."""

from __future__ import annotations

import pytest
import torch

from uno_gym.fusion import FUSION_RULES, calibrated_probs, noisy_or, soft_mult
from uno_gym.models import ModelConfig, build
from uno_gym.uncertainty import CalibrationStats, entropy, image_mean
from uno_gym.uno import UNOFusion, fit_calibration, per_image_metrics, uno_fuse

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


def _crafted_stats(entropy_mean: float, temperature_mean: float = 1e-3) -> CalibrationStats:
    m = {e: {"entropy": entropy_mean, "temperature": temperature_mean} for e in INPUTS}
    s = {e: {"entropy": entropy_mean / 10, "temperature": temperature_mean / 1e3} for e in INPUTS}
    return CalibrationStats(num_classes=C, mean=m, std=s)


class _Leak(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(4, C, 3, padding=1)

    def forward(self, rgb, depth):
        return self.conv(torch.cat([rgb, depth], 1))


@pytest.fixture(scope="module")
def varied():
    """Small conv experts whose entropy and temperature vary from image to image (untrained SegNets barely do)."""
    torch.manual_seed(3)
    experts = {"rgb": torch.nn.Conv2d(3, C, 3, padding=1), "depth": torch.nn.Conv2d(1, C, 3, padding=1)}
    tempnets = {k: torch.nn.Sequential(torch.nn.Conv2d(n, 1, 1), torch.nn.Softplus()) for k, n in (("rgb", 3), ("depth", 1))}
    for t in tempnets.values():  # temperature follows the image's mean level, entropy its contrast
        torch.nn.init.constant_(t[0].weight, 1.0)
    g = torch.Generator().manual_seed(5)
    scale = torch.logspace(-1, 1, 8).reshape(-1, 1, 1, 1)
    level = torch.randperm(8, generator=g).float().reshape(-1, 1, 1, 1) - 4
    rgb = torch.randn(8, 3, 16, 16, generator=g) * scale + level
    depth = torch.randn(8, 1, 16, 16, generator=g) * scale.flip(0) + level.flip(0)
    return (experts, tempnets, _Leak()), (rgb, depth)


def _median_stats(parts, rgb, depth) -> CalibrationStats:
    """Statistics at each expert's median entropy and temperature on this batch: half the images beyond each."""
    experts, tempnets, _ = parts
    mean, std = {}, {}
    for name, x in (("rgb", rgb), ("depth", depth)):
        e = image_mean(entropy(experts[name](x)))
        t = image_mean(tempnets[name](x))
        # thresholds mu + sigma (entropy) and mu - sigma (temperature) at the medians; small mu_E: steep ratio
        e_med, t_med = float(e.median()), float(t.median())
        mean[name] = {"entropy": 0.9 * e_med, "temperature": t_med + 1e-6}
        std[name] = {"entropy": 0.1 * e_med, "temperature": 1e-6}
    return CalibrationStats(num_classes=C, mean=mean, std=std)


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
def test_forward_is_the_papers_composition(varied):
    parts, (rgb, depth) = varied
    experts, tempnets, leak = parts
    stats = _median_stats(parts, rgb, depth)  # some images beyond mu + sigma (entropy) / below mu - sigma (temp.)
    uno = UNOFusion(experts, INPUTS, tempnets, stats, leak=leak, metrics=("entropy", "temperature"))
    probs, deltas = uno(rgb, depth)
    manual = {}
    for name, x in (("rgb", rgb), ("depth", depth)):
        z = experts[name](x)
        e = per_image_metrics(experts[name], tempnets[name], x, ("entropy", "temperature"))
        d_e, d_t = stats.ratio(name, "entropy", e["entropy"]), stats.ratio(name, "temperature", e["temperature"])
        # both metrics bind somewhere, so the falling-temperature ratio and the min are really exercised
        assert (d_t < 1).any() and (d_e < 1).any()
        d = torch.minimum(d_e, d_t)
        assert not torch.equal(d, d_e) and not torch.equal(d, d_t), (d_e, d_t)
        assert torch.allclose(deltas[name], d, atol=1e-6)
        manual[name] = torch.softmax(z * d[:, None, None, None], 1)
    d_leak = torch.minimum(deltas["rgb"], deltas["depth"])
    p_leak = torch.softmax(leak(rgb, depth) * d_leak[:, None, None, None], 1)
    assert torch.allclose(probs, noisy_or(manual, leak=p_leak), atol=1e-6)


def _reference(uno: UNOFusion, rgb, depth, drop=()):
    """The pre-``uno_fuse`` implementation: float64 ratios via CalibrationStats, dict-based rules with checks."""
    names = [n for n in uno.experts if n not in drop]
    use_leak = uno.leak is not None and "leak" not in drop
    logits, values = {}, {}
    for n in names:
        x = rgb if uno.inputs[n] == "rgb" else depth
        logits[n] = uno.experts[n](x)
        if uno.uses_deviation:
            values[n] = per_image_metrics(uno.experts[n], uno.tempnets[n] if n in uno.tempnets else None, x,
                                          uno.metrics)
    b = rgb.shape[0]
    deltas = uno.stats.delta_min(values, uno.metrics) if uno.uses_deviation else {n: torch.ones(b) for n in names}
    if use_leak:
        logits["leak"] = uno.leak(rgb, depth)
        deltas["leak"] = torch.stack([deltas[n] for n in names]).amin(0) if names else torch.ones(b)
    probs = {n: calibrated_probs(z, deltas[n] / uno.temperatures.get(n, 1.0)) for n, z in logits.items()}
    leak_p = probs.pop("leak", None)
    return FUSION_RULES[uno.fusion](probs, leak=leak_p), deltas


@pytest.mark.parametrize("fusion", sorted(FUSION_RULES))
@pytest.mark.parametrize("variant", ["uno++", "uno", "plain", "scaled+leak", "drop_depth", "mc"])
@torch.no_grad()
def test_matches_the_reference_implementation(varied, parts, fusion, variant):
    (experts, tempnets, leak), (rgb, depth) = varied
    if variant == "mc":  # MC dropout needs SegNets
        experts = parts[0]
    stats = _median_stats(parts, rgb, depth)
    drop = ()
    if variant == "uno++":
        uno = UNOFusion(experts, INPUTS, tempnets, stats, leak=leak, fusion=fusion)
    elif variant == "uno":
        uno = UNOFusion(experts, INPUTS, tempnets, stats, fusion=fusion)
    elif variant == "plain":
        uno = UNOFusion(experts, INPUTS, fusion=fusion, metrics=())
    elif variant == "scaled+leak":
        uno = UNOFusion(experts, INPUTS, tempnets, stats, leak=leak, fusion=fusion,
                        temperatures={"rgb": 2.0, "depth": 0.7, "leak": 1.5})
    elif variant == "drop_depth":
        uno, drop = UNOFusion(experts, INPUTS, tempnets, stats, leak=leak, fusion=fusion), ("depth",)
    else:
        mc_stats = CalibrationStats(num_classes=C, mean={n: {"entropy": 1.0, "mutual_information": 1e-4} for n in INPUTS},
                                    std={n: {"entropy": 0.1, "mutual_information": 1e-5} for n in INPUTS})
        uno = UNOFusion(experts, INPUTS, None, mc_stats, fusion=fusion, metrics=("entropy", "mutual_information"),
                        mc_samples=3)
    if variant == "mc":  # MC dropout draws random masks: same seed for both
        torch.manual_seed(0)
        probs, deltas = uno(rgb, depth, drop=drop)
        torch.manual_seed(0)
        ref, ref_deltas = _reference(uno, rgb, depth, drop)
    else:
        probs, deltas = uno(rgb, depth, drop=drop)
        ref, ref_deltas = _reference(uno, rgb, depth, drop)
    assert set(deltas) == set(ref_deltas)
    for n in deltas:
        torch.testing.assert_close(deltas[n], ref_deltas[n].float(), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(probs, ref, atol=1e-5, rtol=1e-4)
    if variant not in ("plain",):
        assert any(bool((d < 1).any()) for d in deltas.values()) or variant == "mc"


def test_uno_fuse_is_stable_on_extreme_logits():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(3, 2, C, 4, 4, generator=g) * 1e4
    for rule in FUSION_RULES:
        probs, delta = uno_fuse(logits, {}, rule=rule)
        assert torch.isfinite(probs).all() and torch.allclose(probs.sum(1), torch.ones(()), atol=1e-5)
        assert torch.equal(delta, torch.ones(3, 2))
    probs, _ = uno_fuse(logits, {}, rule="noisy_or")
    ref = noisy_or({str(i): torch.softmax(z, 1) for i, z in enumerate(logits)})
    torch.testing.assert_close(probs, ref, atol=1e-5, rtol=1e-4)


@torch.no_grad()
def test_leak_alone_has_no_delta_to_inherit(parts, data, stats):
    experts, tempnets, leak = parts
    rgb, depth = data[0]
    uno = UNOFusion(experts, INPUTS, tempnets, stats, leak=leak)
    with pytest.raises(ValueError, match="leak expert's δ is the min"):
        uno(rgb, depth, drop=["rgb", "depth"])
    with pytest.raises(ValueError, match="leak expert's δ is the min"):
        uno.fuse_logits({}, {}, leak(rgb, depth))
    # without uncertainty every δ is 1 by definition: the leak alone is its own softmax
    probs, deltas = UNOFusion(experts, INPUTS, leak=leak)(rgb, depth, drop=["rgb", "depth"])
    assert set(deltas) == {"leak"} and torch.equal(deltas["leak"], torch.ones(4))
    torch.testing.assert_close(probs, torch.softmax(leak(rgb, depth), 1), atol=1e-5, rtol=1e-4)


@torch.no_grad()
def test_one_network_runner_for_forward_collection_and_calibration(varied, monkeypatch):
    """forward, collect and fit_calibration all run the networks through run_networks, with the same values."""
    parts, (rgb, depth) = varied
    experts, tempnets, leak = parts
    stats = _median_stats(parts, rgb, depth)
    uno = UNOFusion(experts, INPUTS, tempnets, stats, leak=leak)
    calls = []
    original = UNOFusion.run_networks

    def spy(self, *args, **kwargs):
        out = original(self, *args, **kwargs)
        calls.append(out)
        return out

    monkeypatch.setattr(UNOFusion, "run_networks", spy)
    uno(rgb, depth)
    logits, values, _ = uno.collect(rgb, depth)
    fitted = fit_calibration(uno, [(rgb, depth)], metrics=("temperature", "entropy"))
    assert len(calls) == 3
    assert calls[0].leak is not None and set(calls[0].values["rgb"]) == {"temperature"}
    for name in INPUTS:  # the TempNet runs on the full-resolution input everywhere, calibration included
        t = image_mean(tempnets[name](rgb if name == "rgb" else depth))
        torch.testing.assert_close(calls[0].values[name]["temperature"], t)
        torch.testing.assert_close(values[name]["temperature"], t)
        assert fitted.mean[name]["temperature"] == pytest.approx(float(t.double().mean()), rel=1e-6)
        assert fitted.mean[name]["entropy"] == pytest.approx(float(entropy(logits[name]).mean()), rel=1e-5)


def test_tempnet_stride_is_gone(varied):
    (experts, tempnets, _), _ = varied
    with pytest.raises(TypeError, match="tempnet_stride"):
        UNOFusion(experts, INPUTS, tempnets, tempnet_stride=2)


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
