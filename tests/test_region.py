"""Fusion by region: local deviation ratios, per-pixel Noisy-Or and the region switch, and their front-ends."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch

import uno_gym
from uno_gym import catalog
from uno_gym.fusion import combine_delta_switch, combine_noisy_or
from uno_gym.local_uncertainty import (
    CONTRAST_FLOOR,
    FITTED_METRICS,
    LOCAL_METRICS,
    LocalDelta,
    LocalStats,
    entropy_map,
    input_contrast_map,
    patch_means,
)
from uno_gym.region import RegionFusion, region_fuse
from uno_gym.uncertainty import DELTA_FLOOR

ROOT = Path(__file__).resolve().parents[1]


def _stats(mean: float = 1.0, std: float = 0.1, patch: int = 4, grid: tuple[int, int] = (2, 2),
           metrics: tuple[str, ...] = LOCAL_METRICS) -> LocalStats:
    shape = (2, len(metrics), *grid)
    return LocalStats(patch, ("rgb", "depth"), metrics, np.full(shape, mean), np.full(shape, std), 10)


def test_patch_means_average_whole_squares_and_name_the_valid_sizes():
    x = torch.arange(16.0).reshape(1, 4, 4)
    assert torch.equal(patch_means(x, 2), torch.tensor([[[2.5, 4.5], [10.5, 12.5]]]))
    with pytest.raises(ValueError, match="does not divide into 3x3 patches"):
        patch_means(x, 3)


def test_local_stats_fit_per_position_and_round_trip():
    rng = np.random.default_rng(0)
    maps = {e: {m: rng.random((5, 8, 8)) for m in LOCAL_METRICS} for e in ("rgb", "depth")}
    stats = LocalStats.fit(maps, 4)
    grid = maps["depth"]["entropy"].reshape(5, 2, 4, 2, 4).mean(axis=(2, 4))
    assert stats.grid == (2, 2) and stats.frames == 5
    np.testing.assert_allclose(stats.mean[1, 1], grid.mean(axis=0))
    np.testing.assert_allclose(stats.std[1, 1], grid.std(axis=0))
    again = LocalStats.from_dict(json.loads(json.dumps(stats.to_dict())))
    np.testing.assert_array_equal(again.mean, stats.mean)
    assert again.experts == stats.experts and again.patch == 4
    assert again.subset(["depth"]).experts == ("depth",)
    with pytest.raises(ValueError, match=r"no local statistics for \[.lidar.\]"):
        stats.subset(["lidar"])
    with pytest.raises(ValueError, match="no 'entropy' maps"):
        LocalStats.fit({"rgb": {"temperature": maps["rgb"]["temperature"]}}, 4)


def test_local_delta_falls_only_around_the_uncertain_patch():
    stats = _stats(mean=1.0, std=0.1, patch=4, grid=(2, 2))
    maps = torch.ones(2, 2, 1, 8, 8)  # (E, M, B, H, W) at the in-distribution mean: δ = 1
    maps[0, 1, 0, :4, :4] = 5.0  # rgb entropy high in the top-left patch only
    delta = LocalDelta(stats, ["rgb", "depth"])
    grid = delta.grid(maps)
    assert torch.allclose(grid[1], torch.ones(1, 2, 2))  # depth healthy everywhere
    assert grid[0, 0, 0, 0] < 0.3 and torch.allclose(grid[0, 0, 1, 1], torch.tensor(1.0))
    smooth = delta(maps)
    assert smooth.shape == (2, 1, 8, 8) and float(smooth.min()) >= DELTA_FLOOR and float(smooth.max()) <= 1.0
    assert smooth[0, 0, 0, 0] < smooth[0, 0, 7, 7] and torch.allclose(smooth[0, 0, 7, 7], torch.tensor(1.0))
    with pytest.raises(ValueError, match="patch grid"):
        delta(torch.ones(2, 2, 1, 16, 16))


def test_temperature_falls_count_as_uncertain():
    stats = _stats(mean=1.0, std=0.1, patch=4, grid=(1, 1))
    maps = torch.ones(2, 2, 1, 4, 4)
    maps[1, 0] = 0.2  # depth TempNet temperature far below its in-distribution mean
    grid = LocalDelta(stats, ["rgb", "depth"]).grid(maps)
    assert float(grid[0]) == 1.0 and float(grid[1]) < 0.5


def test_input_contrast_is_zero_where_the_image_stops_changing():
    ramp = torch.linspace(0, 1, 8).repeat(1, 1, 8, 1)  # (1, 1, 8, 8): rises along each row
    c = input_contrast_map(ramp)
    assert c.shape == (1, 8, 8) and torch.allclose(c, torch.full((1, 8, 8), 1 / 7 + CONTRAST_FLOOR))
    stuck = ramp.clone()
    stuck[..., 4:, :] = 0.5  # the lower half flat-lined (a stuck sensor)
    c = input_contrast_map(stuck)
    assert torch.allclose(c[0, 5:, :], torch.tensor(CONTRAST_FLOOR)) and float(c[0, :3].min()) > 0.1
    rgb = torch.rand(2, 3, 8, 8)
    assert input_contrast_map(rgb).shape == (2, 8, 8)


def test_the_input_contrast_takes_weight_from_a_stuck_sensor_where_the_expert_stays_confident():
    """A flat-lined depth patch: its expert's entropy and temperature look in distribution (δ = 1 by them), but its
    contrast falls from the position's usual 0.1 to 0, so the -ic δ drops there and only there."""
    stats = _stats(mean=1.0, std=0.1, patch=4, grid=(2, 2), metrics=FITTED_METRICS)
    stats.mean[:, 2] = 0.1
    stats.std[:, 2] = 0.01
    maps = torch.ones(2, 3, 1, 8, 8)
    maps[:, 2] = 0.1  # contrast as in distribution
    maps[1, 2, 0, 4:, :] = CONTRAST_FLOOR  # depth stuck in the lower half: only the floor
    plain = LocalDelta(stats, ["rgb", "depth"], LOCAL_METRICS).grid(maps[:, :2])
    ic = LocalDelta(stats, ["rgb", "depth"], FITTED_METRICS).grid(maps)
    assert torch.allclose(plain, torch.ones_like(plain))
    assert torch.allclose(ic[0], torch.ones(1, 2, 2)) and torch.allclose(ic[1, 0, 0], torch.ones(2))
    assert float(ic[1, 0, 1].max()) == pytest.approx(0.11, abs=1e-6)  # (v + sigma) / mu = (0.001 + 0.01) / 0.1
    sky = _stats(mean=1.0, std=0.1, patch=4, grid=(2, 2), metrics=FITTED_METRICS)
    sky.mean[:, 2] = CONTRAST_FLOOR  # a position that is flat in distribution (the sky): no contrast is no evidence
    sky.std[:, 2] = 0.0
    maps[1, 2, 0, 4:, :] = CONTRAST_FLOOR
    assert torch.allclose(LocalDelta(sky, ["rgb", "depth"], FITTED_METRICS).grid(maps), torch.ones(2, 1, 2, 2))


def test_region_noisy_or_at_delta_one_is_the_papers_noisy_or():
    torch.manual_seed(0)
    logits = torch.randn(2, 3, 5, 4, 4)
    ones = torch.ones(2, 3, 4, 4)
    expected = combine_noisy_or(list(torch.softmax(logits, dim=2).unbind(0)))
    assert torch.allclose(region_fuse(logits, ones), expected, atol=1e-6)


def test_region_fusion_follows_the_healthy_expert_region_by_region():
    c = 4
    rgb = torch.zeros(1, c, 2, 2)
    depth = torch.zeros(1, c, 2, 2)
    rgb[0, 0] = 6.0  # rgb says class 0 everywhere
    depth[0, 1] = 4.0  # depth says class 1 everywhere, less sharply
    logits = torch.stack([rgb, depth])
    delta = torch.ones(2, 1, 2, 2)
    delta[0, 0, :, 0] = DELTA_FLOOR  # rgb degraded in the left column
    delta[1, 0, :, 1] = DELTA_FLOOR  # depth degraded in the right column
    fused = region_fuse(logits, delta).argmax(1)[0]
    assert fused[:, 0].tolist() == [1, 1] and fused[:, 1].tolist() == [0, 0]
    switched = region_fuse(logits, delta, rule="delta_switch")
    assert torch.allclose(switched[0, :, :, 0], torch.softmax(depth, 1)[0, :, :, 0])
    assert torch.allclose(switched[0, :, :, 1], torch.softmax(rgb, 1)[0, :, :, 1])
    with pytest.raises(ValueError, match="no leak"):
        region_fuse(logits, delta, leak_logits=rgb, rule="delta_switch")
    with pytest.raises(ValueError, match="valid: \\['noisy_or', 'delta_switch'\\]"):
        region_fuse(logits, delta, rule="soft_mult")


def test_the_region_link_lets_the_less_trusted_expert_leave_only_where_it_is_less_trusted():
    torch.manual_seed(0)
    logits = torch.randn(2, 1, 4, 2, 2) * 3
    leak = torch.randn(1, 4, 2, 2)
    healthy = torch.ones(2, 1, 2, 2)
    for leak_logits in (None, leak):  # where both experts are trusted alike, any k fuses as the paper does
        assert torch.allclose(region_fuse(logits, healthy, leak_logits, link_power=8.0),
                              region_fuse(logits, healthy, leak_logits), atol=1e-6)
    delta = healthy.clone()
    delta[1, 0, 0, 0] = 0.5  # depth half-trusted in one pixel
    plain, linked = region_fuse(logits, delta), region_fuse(logits, delta, link_power=64.0)
    rgb_alone = torch.softmax(logits[0], dim=1)
    assert torch.allclose(linked[..., 0, 0], rgb_alone[..., 0, 0], atol=1e-4)  # (1/2)^64: depth left the product
    assert not torch.allclose(plain[..., 0, 0], rgb_alone[..., 0, 0], atol=1e-2)
    assert torch.allclose(linked[..., 1, :], plain[..., 1, :], atol=1e-6)  # elsewhere untouched
    w = 0.5 ** 2  # a moderate k: the weighted Noisy-Or by hand
    p = torch.softmax(logits * delta.unsqueeze(2), dim=2)
    by_hand = combine_noisy_or([p[0][..., 0, 0], p[1][..., 0, 0] * w])
    assert torch.allclose(region_fuse(logits, delta, link_power=2.0)[..., 0, 0], by_hand, atol=1e-6)
    with pytest.raises(ValueError, match="a link weights a Noisy-Or"):
        region_fuse(logits, delta, rule="delta_switch", link_power=2.0)
    with pytest.raises(ValueError, match="link_power must be >= 0"):
        region_fuse(logits, delta, link_power=-1.0)


def test_the_patch_and_link_rule_prefers_the_simpler_within_a_tie():
    from uno_gym.agents.calibrate.local import pick

    ind, grid = ["fog_0"], ["a", "b"]
    table = {"0": {"fog_0": 80.0, "a": 50.0, "b": 50.0}, "4": {"fog_0": 79.5, "a": 60.0, "b": 50.05},
             "8": {"fog_0": 79.5, "a": 60.1, "b": 50.0}, "16": {"fog_0": 70.0, "a": 90.0, "b": 90.0}}
    chosen, summary = pick(table, ind, grid, ["0", "4", "8", "16"])
    assert chosen == "4"  # 16 loses too much in distribution; 8 beats 4 by 0.025 points, inside the tie
    assert summary["8"]["validation_grid"] == pytest.approx(55.05)


def test_delta_switch_takes_per_image_and_per_pixel_deltas():
    ps = [torch.full((1, 2, 1, 2), 0.5), torch.tensor([[[[0.9, 0.2]], [[0.1, 0.8]]]])]
    per_image = combine_delta_switch(ps, torch.tensor([[0.2], [0.9]]))
    assert torch.equal(per_image, ps[1])
    per_pixel = combine_delta_switch(ps, torch.tensor([[[[1.0, 0.1]]], [[[0.5, 0.6]]]]))
    assert per_pixel[0, :, 0, 0].tolist() == [0.5, 0.5] and torch.allclose(per_pixel[0, :, 0, 1], ps[1][0, :, 0, 1])
    with pytest.raises(ValueError, match="delta must be"):
        combine_delta_switch(ps, torch.ones(2, 1, 2))


def test_the_region_switch_keeps_the_first_expert_where_both_are_healthy_up_to_rounding():
    logits = torch.stack([torch.tensor([[[[3.0]], [[0.0]]]]), torch.tensor([[[[0.0]], [[3.0]]]])])  # (2, 1, 2, 1, 1)
    rounding = torch.tensor([[[[0.99999994]]], [[[1.0]]]])
    assert region_fuse(logits, rounding, rule="delta_switch").argmax(1).item() == 0
    clearly = torch.tensor([[[[0.5]]], [[[1.0]]]])
    assert region_fuse(logits, clearly, rule="delta_switch").argmax(1).item() == 1


def _tiny_region(rule: str = "noisy_or", leak: bool = True, metrics: tuple[str, ...] = LOCAL_METRICS) -> RegionFusion:
    from uno_gym.models.config import ModelConfig
    from uno_gym.models.segnet import SegNet
    from uno_gym.models.ssma import SSMA
    from uno_gym.models.tempnet import TempNet

    torch.manual_seed(0)
    cfg = ModelConfig(width=4, tempnet_width=2, ssma_width=4)
    experts = {"rgb": SegNet(3, 5, width=cfg.width, depth=cfg.depth), "depth": SegNet(1, 5, width=cfg.width,
                                                                                         depth=cfg.depth)}
    tempnets = {"rgb": TempNet(3, width=2), "depth": TempNet(1, width=2)}
    ssma = SSMA(5, width=4) if leak else None
    return RegionFusion(experts, {"rgb": "rgb", "depth": "depth"}, tempnets,
                        _stats(1.5, 0.2, 8, (2, 2), metrics=FITTED_METRICS), rule=rule, leak=ssma,
                        metrics=metrics).eval()


@pytest.mark.parametrize("rule,leak,metrics", [("noisy_or", True, LOCAL_METRICS), ("delta_switch", False, LOCAL_METRICS),
                                               ("noisy_or", True, FITTED_METRICS),
                                               ("delta_switch", False, FITTED_METRICS)])
def test_region_module_fast_path_matches_eager(rule, leak, metrics):
    from uno_gym.perception.loader import LearnedFrontEnd

    module = _tiny_region(rule, leak, metrics)
    assert module.stats.metrics == metrics and len(module.inference_graph()(torch.zeros(1, 3, 16, 16),
                                                                             torch.zeros(1, 1, 16, 16))) == (
        2 + (metrics == FITTED_METRICS) + leak)
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (3, 16, 16, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 40.0, (3, 16, 16, 1)).astype(np.float32)
    eager = LearnedFrontEnd("r", module, 5, 50.0, tuple("abcde"), frame_size=(16, 16), backend="eager")
    fast = LearnedFrontEnd("r", module, 5, 50.0, tuple("abcde"), frame_size=(16, 16), backend="torch")
    (pe, de), (pf, df) = eager.predict(rgb, depth), fast.predict(rgb, depth)
    assert pe.shape == (3, 5, 16, 16) and np.allclose(pe.sum(1), 1.0, atol=1e-5)
    np.testing.assert_allclose(pf, pe, atol=1e-4)
    assert set(de) == {"rgb", "depth"} and all(np.all((v >= 0) & (v <= 1)) for v in de.values())
    np.testing.assert_allclose(df["rgb"], de["rgb"], atol=1e-5)


def test_region_module_refuses_what_it_cannot_use():
    module = _tiny_region()
    with pytest.raises(ValueError, match="needs a TempNet"):
        RegionFusion(dict(module.experts), module.inputs, {"rgb": module.tempnets["rgb"]}, module.stats)
    with pytest.raises(ValueError, match="unknown region rule"):
        RegionFusion(dict(module.experts), module.inputs, dict(module.tempnets), module.stats, rule="soft_mult")
    with pytest.raises(ValueError, match="no leak"):
        RegionFusion(dict(module.experts), module.inputs, dict(module.tempnets), module.stats, rule="delta_switch",
                     leak=module.leak)


def test_region_front_ends_are_variants_that_read_the_local_key():
    with uno_gym.registry_scope():
        from uno_gym import region_front_ends

        region_front_ends.register()
        for name, (base, calibration) in region_front_ends.REGION_FRONT_ENDS.items():
            entry = catalog.front_end(name)
            assert entry.calibration == calibration and entry.fusion == catalog.front_end(base).fusion
            assert catalog.CALIBRATIONS[calibration].local_metrics[:2] == LOCAL_METRICS
            assert catalog.loop_calibrated(name) and entry.study_rank is None
            link = catalog.CALIBRATIONS[calibration].local_link
            assert [a.key for a in entry.artefacts()] == ["local", *([link.key] if link else [])]
    assert "uno++-region" not in catalog.front_ends()


@pytest.mark.slow
def test_region_front_ends_load_from_weights_with_local_statistics(tiny_study, tmp_path):
    from uno_gym.agents.calibrate.local import LINK_KEY, choose_link, choose_patch, local_maps
    from uno_gym.perception import load_front_end, loop_calibration
    from uno_gym.perception.dataset import load_split

    root, _, _ = tiny_study
    weights = tmp_path / "w"
    shutil.copytree(root / "weights", weights)
    with uno_gym.registry_scope():
        from uno_gym import region_front_ends

        region_front_ends.register()
        with pytest.raises(ValueError, match="calibrate local"):
            load_front_end("uno++-region", env="Navigate", weights=weights)
        val, _ = load_split(root / "data", "val")
        maps = local_maps(weights, val["rgb"], val["depth"])
        assert maps["rgb"]["entropy"].shape == val["segmentation"].shape
        assert maps["depth"]["input_contrast"].shape == val["segmentation"].shape
        candidates = {p: LocalStats.fit(maps, p, FITTED_METRICS) for p in (4, 8)}
        chosen, selection = choose_patch(weights, root / "data", candidates, progress=False)
        assert chosen in (4, 8) and set(selection["miou"]["4"]) >= set(catalog.protocol_grid("v1", validation=True))
        value = {"patch": chosen, "candidates": {str(p): s.to_dict() for p, s in candidates.items()},
                 "selection": selection}
        loop_calibration.update(weights, {"local": value}, command="test")
        load_front_end("uno++-region-ic", env="Navigate", weights=weights)
        with pytest.raises(ValueError, match="local_link_power.*calibrate local"):
            load_front_end("uno++-region-link", env="Navigate", weights=weights)
        power, link_selection = choose_link(weights, root / "data", candidates[chosen], powers=(0.0, 4.0),
                                            progress=False)
        assert power in (0.0, 4.0) and set(link_selection["miou"]) == {"0", "4"}
        loop_calibration.update(weights, {LINK_KEY: power}, command="test")
        env = gymnasium.make("uno_gym/Navigate-v0", width=32, height=32)
        for name in region_front_ends.REGION_FRONT_ENDS:
            fe = load_front_end(name, env="Navigate", weights=weights)
            assert fe.module.stats.patch == chosen and fe.backend != "eager"
            assert fe.module.link_power == (power if name == "uno++-region-link" else 0.0)
            uno_gym.check_front_end(fe, env)
            probs, deltas = fe.predict(val["rgb"][:4], val["depth"][:4])
            eager = load_front_end(name, env="Navigate", weights=weights, backend="eager")
            eager_probs = eager.predict(val["rgb"][:4], val["depth"][:4])[0]
            np.testing.assert_allclose(probs, eager_probs, atol=1e-4)
            assert set(deltas) == {"rgb", "depth"}
        env.close()
        spec = importlib.util.spec_from_file_location("region_cost", ROOT / "benchmarks" / "region_cost.py")
        cost = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(cost)
        timed = cost.main(["uno_gym/Navigate-v0", "--weights", str(weights), "--reps", "2"])
        assert set(timed["ratio_to_uno++"]) == set(cost.NAMES) and timed["ratio_to_uno++"]["uno++"] == 1.0
    assert float(entropy_map(torch.zeros(1, 4, 2, 2)).max()) == pytest.approx(np.log(4))


def test_condition_masks_follow_the_frames_regions():
    from uno_gym import conditions as cond_lib
    from uno_gym.perception.frames import condition_frames, condition_frames_and_masks

    rng = np.random.default_rng(0)
    n, h, w = 3, 16, 16
    test = {"rgb": rng.integers(0, 256, (n, h, w, 3), dtype=np.uint8),
            "depth": rng.uniform(1, 40, (n, h, w, 1)).astype(np.float32),
            "segmentation": np.zeros((n, h, w), np.int64), "fog": np.zeros(n, np.float32)}
    name = catalog.VALIDATION_GRIDS["v1"]["complementary"][0]
    rgb, depth, seg, masks = condition_frames_and_masks(test, cond_lib.resolve(name), 50.0, seed=0)
    same = condition_frames(test, cond_lib.resolve(name), 50.0, seed=0)
    assert np.array_equal(rgb, same[0]) and np.array_equal(depth, same[1])
    assert masks["rgb"].shape == (n, h, w) and masks["rgb"].any() and masks["depth"].any()
    assert not (masks["rgb"] & masks["depth"]).any()  # complementary: each sensor dead in a different region
    changed = (rgb != test["rgb"]).any(axis=-1)
    assert not changed[~masks["rgb"]].any()  # RGB changes only where its mask says


def test_region_scores_split_pixels_by_degraded_sensor():
    from uno_gym.agents.inspect.regions import REGIONS, pooled, region_of, region_scores

    masks = {"rgb": np.array([[[True, False], [True, False]]]), "depth": np.array([[[False, False], [True, True]]])}
    region = region_of(masks)
    assert [REGIONS[i] for i in region.ravel()] == ["rgb only", "neither", "both", "depth only"]
    seg = np.zeros((1, 2, 2), np.int64)
    pred = np.array([[[1, 0], [0, 0]]])
    rows = region_scores(pred, seg, region, 2)
    assert rows["rgb only"]["accuracy"] == 0.0 and rows["neither"]["accuracy"] == 100.0
    both = pooled({"a": rows, "b": rows}, ["a", "b"])
    assert both["rgb only"]["pixels"] == 2 and both["depth only"]["accuracy"] == 100.0
    from uno_gym.agents.inspect.regions import frame_accuracy, render

    assert frame_accuracy(rows) == 75.0  # 3 of the 4 pixels right
    md = render({"env_id": "uno_gym/Drive-v0", "conditions": ["a", "b"], "pooled_joint_complementary": {"x": both},
                 "by_condition": {"x": {"a": rows, "b": rows}}})
    assert "| x | 100.0 | 0.0 | 100.0 | 100.0 |" in md and "| x | 75.0 | 75.0 |" in md


@pytest.mark.slow
def test_inspect_regions_writes_its_table_and_figure(tiny_study, tmp_path):
    from uno_gym.cli import main

    root, _, _ = tiny_study
    out = tmp_path / "regions"
    conds = ",".join(catalog.VALIDATION_GRIDS["v1"]["complementary"])
    assert main(["inspect", "regions", "uno_gym/Navigate-v0", "--data", str(root / "data"), "--weights",
                 str(root / "weights"), "--front-ends", "rgb,depth,uno++,privileged-switch,uno++-region",
                 "--conditions", conds,
                 "--out", str(out)]) == 0
    result = json.loads((out / "regions.json").read_text())
    assert result["front_ends"] == ["rgb", "depth", "uno++", "privileged-switch"] and "uno++-region" in result["skipped"]
    told = result["pooled_joint_complementary"]["privileged-switch"]  # told where each sensor is degraded
    alone = {m: result["pooled_joint_complementary"][m] for m in ("rgb", "depth")}
    assert told["rgb only"]["accuracy"] == alone["depth"]["rgb only"]["accuracy"]
    assert told["depth only"]["accuracy"] == alone["rgb"]["depth only"]["accuracy"]
    assert set(result["pooled_joint_complementary"]["uno++"]) == {"neither", "rgb only", "depth only", "both"}
    assert (out / "regions.png").stat().st_size > 0 and "| uno++ |" in (out / "regions.md").read_text()
